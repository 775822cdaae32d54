"""Action-driven episodes of the episode engine (:meth:`EpisodeBatch.start`) and the replay
step (:mod:`merge_env.sim.replay`), against independent references: a loop of ``sim_step`` with
the actions' override, and a hand-over scene whose answer is known."""

from __future__ import annotations

import numpy as np
import pytest

from merge_env.config import DEFAULT_TIME
from merge_env.sim.cases import simulate_cases
from merge_env.sim.drivers import get_preset
from merge_env.sim.dynamics import DynamicsParams
from merge_env.sim.episodes import EpisodeBatch
from merge_env.sim.replay import ReplayLog, handover_rule, replay_scenario
from merge_env.sim.sampling import sample_scenarios
from merge_env.sim.scenario import N_NOISE, Override
from merge_env.sim.state import HOST, TARGET, SceneState
from merge_env.sim.step import sim_step

PRESET = "i80_congested"


def _commands(rng, k):
    return {HOST: np.array([rng.uniform(-2.0, 1.5), rng.uniform(-1.0, 0.3)]),
            TARGET: np.array([rng.uniform(-2.0, 1.5), 0.0])} if k % 7 else {HOST: np.array([0.5, -0.5])}


@pytest.mark.parametrize("noise", [0.0, 0.5])
def test_action_driven_episode_equals_a_sim_step_loop(noise):
    dyn = DynamicsParams(accel_noise=noise)
    sim, params, _ = sample_scenarios([7], PRESET, None, dyn=dyn)
    eng = EpisodeBatch(PRESET, max_steps=100)
    gen, ref_gen = np.random.default_rng(11), np.random.default_rng(11)
    eng.start(0, sim, params, rng=gen)
    a_rng, b_rng = np.random.default_rng(3), np.random.default_rng(3)
    ref = sim
    for k in range(80):
        eps = gen.standard_normal(N_NOISE)
        eng.step(actions={0: _commands(a_rng, k)}, eps={0: eps})
        # the reference: the override of the commands, the same innovations and noise stream
        cmds = _commands(b_rng, k)
        V = ref.scene.n_vehicles
        mask, act = np.zeros((1, V), bool), np.zeros((1, V, 2))
        for s, c in cmds.items():
            mask[0, s], act[0, s] = True, c
        ref = sim_step(ref, params, ref_gen.standard_normal((1, N_NOISE)), Override(act_mask=mask, actions=act),
                       ref_gen)
        got = eng.live_state(0)
        assert np.array_equal(got.scene.kinematics(), ref.scene.kinematics()), k
        assert np.array_equal(got.drivers.merge_step, ref.drivers.merge_step)
        assert np.array_equal(got.drivers.noise, ref.drivers.noise)  # the innovations it was given
    assert eng.step_of(0) == 80
    assert not np.array_equal(eng.live_state(0).scene.x, sim.scene.x)


def test_an_action_driven_episode_leaves_the_plan_driven_ones_alone():
    alone = EpisodeBatch(PRESET, max_steps=40)
    alone.reset({1: 500})
    both = EpisodeBatch(PRESET, max_steps=40)
    both.reset({1: 500})
    sim, params, _ = sample_scenarios([9], PRESET, None)
    both.start(0, sim, params)
    gen = np.random.default_rng(0)
    for _ in range(30):
        xy = alone.kinematics(1)[HOST, :2] + np.array([1.5, -0.05])
        alone.step({1: xy})
        both.step({1: xy}, actions={0: {HOST: np.array([0.3, -0.2])}}, eps={0: gen.standard_normal(N_NOISE)})
        assert np.array_equal(alone.kinematics(1), both.kinematics(1))
    assert sorted(both.ids) == [0, 1] and both.step_of(0) == 30 and not both.handed_over(0)
    both.remove([0])
    assert both.ids == [1] and 0 not in both


def test_start_step_and_release_refuse_what_they_cannot_do():
    sim, params, _ = sample_scenarios([1, 2], PRESET, None)
    eng = EpisodeBatch(PRESET, max_steps=10)
    with pytest.raises(ValueError, match="one scene"):
        eng.start(0, sim, params)
    one, p1 = sim.take([0]), params.take([0])
    eng.start(0, one, p1)
    with pytest.raises(ValueError, match="already live"):
        eng.start(0, one, p1)
    with pytest.raises(ValueError, match="innovations"):
        eng.step(actions={0: {}})
    with pytest.raises(ValueError, match="no log"):
        eng.release(0, [TARGET])
    assert eng.released(0) is None
    with pytest.raises(ValueError, match="not a live plan-driven"):
        eng.branch({0: np.zeros((1, 5, 2))})


@pytest.fixture(scope="module")
def case():
    cs, _ = simulate_cases([0, 1, 2])
    return cs[0]


def test_a_replayed_episode_without_actions_follows_its_log(case):
    preset = get_preset(PRESET)
    sim, params, log = replay_scenario(case, preset, preset.road, DEFAULT_TIME, DynamicsParams(),
                                       np.random.default_rng(0))
    assert isinstance(log, ReplayLog) and log.n_frames == case.n_frames
    eng = EpisodeBatch(preset, max_steps=50)
    eng.start(0, sim, params, log=log)
    gen = np.random.default_rng(1)
    for k in range(1, 30):
        eng.step(actions={0: {}}, eps={0: gen.standard_normal(N_NOISE)})
        kin, pres = eng.kinematics(0), log.present[k]
        np.testing.assert_allclose(kin[pres], log.kin[k][pres, :4], atol=1e-9)  # every vehicle on its log
    assert not eng.released(0).any()
    eng.release(0, [TARGET])
    assert eng.released(0)[TARGET]


def _scene(x, y, v, present=None):
    V = len(x)
    return SceneState.create(x=np.array([x], float), y=np.array([y], float), v=np.array([v], float),
                             length=np.full((1, V), 5.0), width=np.full((1, V), 2.0),
                             present=None if present is None else np.array([present]))


def test_handover_rule_known_answers():
    preset = get_preset(PRESET)
    _, params, _ = sample_scenarios([0], preset, None)
    d = params.drivers
    V = d.v0.shape[1]
    # vehicle 0 deviates (stopped at x = 100, not on its log at 130); vehicle 1 is logged 8 m
    # behind it at 15 m/s (its log had it 38 m behind the logged leader), vehicle 2 400 m behind
    x = [100.0, 87.0, -300.0] + [-1e4 - 100.0 * i for i in range(V - 3)]
    y = [10.0] * V
    v = [0.0, 15.0, 15.0] + [0.0] * (V - 3)
    present = [True, True, True] + [False] * (V - 3)
    scene = _scene(x, y, v, present)
    log_kin = np.zeros((V, 5))
    log_kin[:, 0] = [130.0, 87.0, -300.0, *x[3:]]
    log_kin[:, 1] = 10.0
    logged = np.array([False, True, True] + [False] * (V - 3))
    lp = np.array(present)
    hit = handover_rule(scene, logged, log_kin, lp, d)
    assert hit.tolist() == [False, True, False] + [False] * (V - 3)
    # nobody deviates (vehicle 0 on its log): nobody hands over
    log_kin[0, 0] = 100.0
    assert not handover_rule(scene, logged, log_kin, lp, d).any()
    # a logged vehicle overlapping a deviating one hands over even at rest
    log_kin[0, 0] = 130.0
    scene2 = _scene([100.0, 102.0, -300.0, *x[3:]], y, [0.0] * V, present)
    log2 = log_kin.copy()
    log2[1, 0] = 102.0
    assert handover_rule(scene2, logged, log2, lp, d)[1]
