"""Batched action-driven groups of the episode engine (:meth:`EpisodeBatch.start_group`,
:meth:`EpisodeBatch.restart`) against an independent reference: a loop of ``sim_step`` on the
whole batch, whose restarted rows are rebuilt from the fresh scenes with ``take`` and
``cat_batches`` (no splicing)."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.sim.dynamics import DynamicsParams
from merge_env.sim.episodes import EpisodeBatch, RowInputs, cat_batches
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.scenario import N_NOISE, Override
from merge_env.sim.state import HOST, TARGET
from merge_env.sim.step import sim_step

PRESET = "i80_congested"
B = 6


def _rebuilt(state, fresh, rows, src):
    """``state`` with rows ``rows`` replaced by rows ``src`` of ``fresh``, by concatenation."""
    parts, j = [], {r: s for r, s in zip(rows, src)}
    for r in range(state.scene.batch_size if hasattr(state, "scene") else state.seeds.shape[0]):
        parts.append(fresh.take([j[r]]) if r in j else state.take([r]))
    return cat_batches(parts)


def _inputs(rng, V):
    mask = np.zeros((B, V), bool)
    mask[:, HOST] = True
    mask[::2, TARGET] = True
    act = np.zeros((B, V, 2))
    act[:, HOST] = np.column_stack([rng.uniform(-2.0, 1.5, B), rng.uniform(-1.0, 0.3, B)])
    act[:, TARGET, 0] = rng.uniform(-2.0, 1.5, B)
    return mask, act


def _kinematics_and_params_equal(got, got_p, ref, ref_p):
    assert np.array_equal(got.scene.kinematics(), ref.scene.kinematics())
    assert np.array_equal(got.scene.t, ref.scene.t)
    assert np.array_equal(got.scene.present, ref.scene.present)
    for name in ("merge_step", "host_mode", "noise"):
        assert np.array_equal(getattr(got.drivers, name), getattr(ref.drivers, name)), name
    assert np.array_equal(got_p.seeds, ref_p.seeds)
    assert np.array_equal(got_p.drivers.v0, ref_p.drivers.v0)
    assert np.array_equal(got_p.drivers.wave_phase, ref_p.drivers.wave_phase)


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_a_group_with_restarts_equals_a_sim_step_loop_on_rebuilt_batches(noise):
    dyn = DynamicsParams(accel_noise=noise)
    sim, params, _ = sample_scenarios(list(range(B)), PRESET, None, dyn=dyn)
    fresh, fresh_p, _ = sample_scenarios(list(range(100, 110)), PRESET, None, dyn=dyn)
    eng = EpisodeBatch(PRESET, max_steps=100)
    gen, ref_gen = np.random.default_rng(5), np.random.default_rng(5)
    eng.start_group("g", range(B), sim, params, rng=gen)
    assert eng.group_ids("g") == list(range(B)) and len(eng) == B
    ref, ref_p = sim, params
    a_rng, b_rng = np.random.default_rng(2), np.random.default_rng(2)
    # (step, ended rows, fresh rows): one restart before any step (copies), others after steps
    restarts = {0: ([4], [9]), 12: ([1, 3], [0, 1]), 30: ([5, 0, 2], [2, 3, 4]), 31: ([3], [5])}
    next_id = B
    for k in range(45):
        if k in restarts:
            rows, src = restarts[k]
            new = list(range(next_id, next_id + len(rows)))
            next_id += len(rows)
            ended = [eng.group_ids("g")[r] for r in rows]
            eng.restart(ended, new, fresh, fresh_p, np.array(src))
            ref, ref_p = _rebuilt(ref, fresh, rows, src), _rebuilt(ref_p, fresh_p, rows, src)
            assert [eng.group_ids("g")[r] for r in rows] == new
            assert all(eng.step_of(i) == 0 for i in new) and all(i not in eng for i in ended)
            _kinematics_and_params_equal(eng.group_state("g"), eng.group_params("g"), ref, ref_p)
        V = ref.scene.n_vehicles
        eps = gen.standard_normal((B, N_NOISE))
        mask, act = _inputs(a_rng, V)
        eng.step(groups={"g": RowInputs(mask, act, eps)})
        mask, act = _inputs(b_rng, V)
        ref = sim_step(ref, ref_p, ref_gen.standard_normal((B, N_NOISE)),
                       Override(act_mask=mask, actions=act), ref_gen)
        _kinematics_and_params_equal(eng.group_state("g"), eng.group_params("g"), ref, ref_p)
        for r, i in enumerate(eng.group_ids("g")):  # the per-episode views read the group's rows
            assert np.array_equal(eng.kinematics(i), ref.scene.kinematics()[r])
    assert not np.array_equal(eng.group_state("g").scene.x, sim.scene.x)


def test_a_restart_leaves_states_handed_out_before_the_step_alone():
    sim, params, _ = sample_scenarios(list(range(B)), PRESET, None)
    fresh, fresh_p, _ = sample_scenarios([50], PRESET, None)
    eng = EpisodeBatch(PRESET, max_steps=20)
    eng.start_group("g", range(B), sim, params)
    V = sim.scene.n_vehicles
    inp = RowInputs(np.zeros((B, V), bool), np.zeros((B, V, 2)), np.zeros((B, N_NOISE)))
    eng.step(groups={"g": inp})
    before = eng.group_state("g")
    x_before = before.scene.x.copy()
    eng.step(groups={"g": inp})
    eng.restart([2], [B], fresh, fresh_p)
    assert np.array_equal(before.scene.x, x_before)  # an earlier step's state: never written
    assert np.array_equal(sim.scene.x, sample_scenarios(list(range(B)), PRESET, None)[0].scene.x)
    assert np.array_equal(eng.group_state("g").scene.x[2], fresh.scene.x[0])


def test_group_errors_name_the_problem():
    sim, params, _ = sample_scenarios(list(range(3)), PRESET, None)
    eng = EpisodeBatch(PRESET, max_steps=20)
    with pytest.raises(ValueError, match="expected 3 distinct ids"):
        eng.start_group("g", [0, 0, 1], sim, params)
    eng.start_group("g", [0, 1, 2], sim, params)
    with pytest.raises(ValueError, match="already live"):
        eng.start_group("g", [5, 6, 7], sim, params)
    with pytest.raises(ValueError, match="already live"):
        eng.start_group("h", [2, 6, 7], sim, params)
    with pytest.raises(ValueError, match="needs its inputs"):
        eng.step()
    V = sim.scene.n_vehicles
    with pytest.raises(ValueError, match=r"eps \(3, "):
        eng.step(groups={"g": RowInputs(np.zeros((3, V), bool), np.zeros((3, V, 2)), np.zeros((2, N_NOISE)))})
    with pytest.raises(ValueError, match="no live group 'x'"):
        eng.step(groups={"x": RowInputs(np.zeros((3, V), bool), np.zeros((3, V, 2)), np.zeros((3, N_NOISE)))})
    with pytest.raises(ValueError, match="1 ended episodes, 2 new ids"):
        eng.restart([0], [3, 4], sim, params)
    with pytest.raises(ValueError, match="not live episodes of one group"):
        eng.restart([9], [3], sim, params)
    with pytest.raises(ValueError, match="repeat or are already live"):
        eng.restart([0], [1], sim, params)
    with pytest.raises(KeyError, match="no live group 'x'"):
        eng.group_state("x")
    eng.remove([1])  # a row leaves: the others keep their order
    assert eng.group_ids("g") == [0, 2] and eng.group_state("g").scene.batch_size == 2
    eng.remove([0, 2])
    assert len(eng) == 0
    with pytest.raises(KeyError):
        eng.group_ids("g")
