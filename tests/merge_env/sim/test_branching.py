"""The roll-out's recorded events (issue 21): the host's and target's overlap rows and the host's
road events of every step, computed after the loop for all steps at once, are the rows of
``collision_matrix`` and ``road_events`` of each step's scene."""

import numpy as np

import merge_env.sim.kernels as kernels
from merge_env.sim.branching import BranchResult, join_rows, roll_out_plans
from merge_env.sim.dynamics import collision_matrix, road_events
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.scenario import Override
from merge_env.sim.simulator import sample_scenarios, sim_step
from merge_env.sim.state import HOST, TARGET


def _per_step_events(sim, params, plans, eps):
    """The host / target rows of collision_matrix and the host's road_events of every step of the
    roll-out, scene by scene, the way the simulator's own functions give them."""
    n, T = plans.shape[:2]
    V = sim.scene.n_vehicles
    host, target, road = np.zeros((n, T, V), bool), np.zeros((n, T, V), bool), np.zeros((n, T), bool)
    states = np.zeros((n, T, V, 4))
    mask = np.zeros((n, V), bool)
    mask[:, HOST] = True
    x_prev, y_prev, v_prev = sim.scene.x[:, HOST], sim.scene.y[:, HOST], sim.scene.v[:, HOST]
    st = sim
    for k in range(T):
        x, y = plans[:, k, 0], plans[:, k, 1]
        v = np.maximum((x - x_prev) / 0.1, 0.0)
        kin = np.zeros((n, V, 5))
        kin[:, HOST] = np.stack([x, y, v, (v - v_prev) / 0.1, (y - y_prev) / 0.1], axis=-1)
        st = sim_step(st, params, eps[:, k], Override(act_mask=mask, actions=kin[..., [3, 4]], kin_mask=mask, kin=kin))
        cm = collision_matrix(st.scene)
        host[:, k], target[:, k] = cm[:, HOST], cm[:, TARGET]
        road[:, k] = road_events(st.scene, params.road)[:, HOST]
        states[:, k] = np.stack([st.scene.x, st.scene.y, st.scene.v, st.scene.a], axis=-1)
        x_prev, y_prev, v_prev = x, y, v
    return host, target, road, states


def _mid_episode_plans(seeds, preset, warm, n, rng_seed, speed, drift, T=30):
    """``n`` rows of the scenes of ``seeds`` (repeated) after ``warm`` steps, each with a host
    plan of ``T`` steps at its speed plus a uniform draw in ``speed`` [m/s], drifting sideways
    by a uniform draw in ``drift`` [m] over the horizon, and the rows' next innovations:
    ``(sim, params, plans (n, T, 2), eps (n, T, N_NOISE))``."""
    sim, params, eps = sample_scenarios(list(seeds), preset, None, n_steps=warm + T + 10)
    for k in range(warm):
        sim = sim_step(sim, params, eps[:, k])
    rng = np.random.default_rng(rng_seed)
    rows = np.arange(n) % len(seeds)
    s, p = sim.take(rows), params.take(rows)
    sc = s.scene
    assert params.time.dt == 0.1
    t = np.arange(1, T + 1) * 0.1
    v = sc.v[:, HOST, None] + rng.uniform(*speed, n)[:, None]
    side = rng.uniform(*drift, n)[:, None] * np.linspace(0.0, 1.0, T)
    plans = np.stack([sc.x[:, HOST, None] + v * t, sc.y[:, HOST, None] + side], axis=-1)
    return s, p, plans, np.ascontiguousarray(eps[rows][:, warm:warm + T])


def test_recorded_events_are_each_steps_collision_rows_and_road_events():
    # plans from braking to charging ahead, drifting into the merge lane or off the road's right edge
    s, p, plans, e = _mid_episode_plans(range(12), "i80_congested", 30, 24, 4, (-3.0, 10.0), (-4.0, 2.0))
    res = roll_out_plans(s, p, plans, e)
    host, target, road, _ = _per_step_events(s, p, plans, e)
    # the plans meet both kinds of event (a test that cannot fail otherwise)
    assert host.any(axis=(1, 2)).sum() >= 3 and road.any(axis=1).sum() >= 1
    assert np.array_equal(res.host_overlaps, host)
    assert np.array_equal(res.target_overlaps, target)
    assert np.array_equal(res.host_road, road)
    assert np.array_equal(res.collision, host.any(axis=(1, 2)) | target.any(axis=(1, 2)))


def test_fused_roll_out_equals_stepping_bit_for_bit():
    """The roll-out's T steps run in one kernel call (kernels.roll_out_kernel) once the step
    kernel is compiled: every state equals sim_step's step by step, on both sites."""
    for preset in ("i80_congested", "us101_moderate"):
        s, p, plans, e = _mid_episode_plans(range(100, 110), preset, 20, 20, 7, (-4.0, 6.0), (-1.0, 4.0))
        res = roll_out_plans(s, p, plans, e)
        *_, states = _per_step_events(s, p, plans, e)
        assert np.array_equal(res.states, states), preset
        assert np.array_equal(res.target, states[:, :, TARGET])
    if kernels.libm_trig_is_numpy():  # else the roll-out steps with numpy's trig, as sim_step does
        assert kernels.roll_out_kernel.signatures, "the fused roll-out kernel was not used"


def _cut(result, bounds):
    return [result.rows(lo, hi) for lo, hi in bounds]


def test_join_rows_is_the_concatenation_and_a_view_of_consecutive_row_blocks():
    base = np.arange(120.0).reshape(6, 4, 5)
    full = BranchResult(base[:, :, :4], base[:, 0, 0] > 50, base[:, 1, 1], base.reshape(6, 4, 5, 1)[..., 0],
                        base[:, :, :3] > 40, None, base[:, :, 0] > 60)
    other = BranchResult(*(None if a is None else a.copy() for a in (
        full.target, full.collision, full.min_ttc, full.states, full.host_overlaps, None, full.host_road)))
    for parts, view in [(_cut(full, [(0, 2), (2, 3), (3, 6)]), True), (_cut(full, [(1, 2), (2, 4)]), True),
                        (_cut(full.rows(1, 6), [(0, 2), (2, 5)]), True),  # a cut of a cut: the same source
                        (_cut(full, [(0, 2), (3, 6)]), False), (_cut(full, [(2, 4), (0, 2)]), False),
                        ([full.rows(0, 2), other.rows(2, 3)], False), ([full.rows(0, 2), other], False)]:
        got = join_rows(parts)
        for name in ("target", "collision", "min_ttc", "states", "host_overlaps", "host_road"):
            want = np.concatenate([getattr(p, name) for p in parts])
            assert np.array_equal(getattr(got, name), want), name
        assert got.target_overlaps is None
        assert np.shares_memory(got.states, base) is view
    assert full.rows(-2, 99).start == 4 and full.rows(1, 3).rows(1, 2).start == 2


def test_join_rows_of_an_engines_branches_is_one_block_of_its_roll_out():
    engine = EpisodeBatch("i80_congested", max_steps=40, extra_steps=31)
    engine.reset({0: 3, 1: 4})
    plans = {j: np.stack([np.column_stack([engine.kinematics(j)[HOST, 0] + 2.0 * np.arange(1, 31),
                                           np.full(30, engine.kinematics(j)[HOST, 1])])] * 2)
             for j in (0, 1)}
    got = engine.branch(plans)
    joined = join_rows([got[0], got[1]])
    assert np.shares_memory(joined.states, got[0].states)
    assert np.array_equal(joined.states, np.concatenate([got[0].states, got[1].states]))
    assert np.array_equal(joined.host_overlaps, np.concatenate([got[0].host_overlaps, got[1].host_overlaps]))
