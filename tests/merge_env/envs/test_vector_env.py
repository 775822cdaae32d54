import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from numba import njit

from merge_env.envs.vector_env import EVENTS, RampMergeVectorEnv
from merge_env.sim.kernels import compiled_entry


def _run(seed, n=40, B=16):
    env = RampMergeVectorEnv(B, max_steps=25)
    obs, _ = env.reset(seed=seed)
    acts = np.tile([0.8, 0.0], (B, 1))
    out = [obs]
    for _ in range(n):
        obs, _r, _term, _trunc, _info = env.step(acts)
        out.append(obs)
    return np.array(out), env


def test_shapes_spaces_and_determinism():
    a, env = _run(1)
    b, _ = _run(1)
    assert np.array_equal(a, b)
    assert a.shape == (41, 16, 35) and a.dtype == np.float32
    assert env.observation_space.contains(a[-1])
    assert env.single_action_space.shape == (2,)


def test_next_step_autoreset():
    env = RampMergeVectorEnv(4, max_steps=5)
    env.reset(seed=0)
    acts = np.zeros((4, 2))
    for _k in range(5):
        obs, r, term, trunc, info = env.step(acts)
    assert trunc.all() and not term.any()  # time limit after 5 steps
    obs, r, term, trunc, info = env.step(acts)  # autoreset step
    assert (r == 0).all() and not (term | trunc).any()
    assert (env.sim.scene.t == 0).all()
    assert (obs[:, 34] == 0).all()  # elapsed fraction restarts
    assert set(info["event"].tolist()) <= set(range(len(EVENTS)))


def test_matches_single_scenario_dynamics():
    """Sub-environments are independent: scenario b's trajectory does not depend on the batch."""
    env_a = RampMergeVectorEnv(3, max_steps=100)
    env_a.reset(seed=9)
    env_b = RampMergeVectorEnv(3, max_steps=100)
    env_b.reset(seed=9)
    acts_a = np.zeros((3, 2))
    acts_b = acts_a.copy()
    acts_b[2] = [2.0, 0.0]  # only scenario 2 differs
    for _ in range(20):
        oa, *_ = env_a.step(acts_a)
        ob, *_ = env_b.step(acts_b)
    assert np.array_equal(oa[:2], ob[:2]) and not np.array_equal(oa[2], ob[2])


def test_bad_actions_raise():
    env = RampMergeVectorEnv(2)
    env.reset(seed=0)
    with pytest.raises(ValueError, match="shape"):
        env.step(np.zeros((3, 2)))
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([[0.0, 0.0], [np.nan, 0.0]]))
    with pytest.raises(ValueError, match="outside"):
        env.step(np.array([[0.0, 0.0], [5.0, 0.0]]))
    with pytest.raises(ValueError, match="num_envs"):
        RampMergeVectorEnv(0)


def _same_step_run():
    env = RampMergeVectorEnv(8, max_steps=7, autoreset_mode="same_step")
    obs, _ = env.reset(seed=2)
    out, fin = [obs], []
    for _ in range(20):
        obs, _r, _te, _tr, info = env.step(np.tile([0.6, -0.4], (8, 1)))
        out.append(obs)
        fin.append(np.where(info["_final_obs"][:, None], info["final_obs"], 0.0))
    return np.array(out), np.array(fin)


def test_same_step_autoreset_identical_on_fused_and_batch_paths(monkeypatch):
    """``SAME_STEP`` autoreset gives the same observations on the fused step and on the
    batch-by-batch step (``sim_step``, as for searched leaders)."""
    fused = _same_step_run()
    monkeypatch.setattr(RampMergeVectorEnv, "_init_buffers", lambda env: None)  # no fused step
    batch = _same_step_run()
    for a, b in zip(fused, batch):
        np.testing.assert_array_equal(a, b)
    assert (fused[1] != 0).any()  # episodes did end (time limit 7 in 20 steps)


def _next_step_run():
    env = RampMergeVectorEnv(9, max_steps=6)
    env.reset(seed=4)
    rng = np.random.default_rng(0)
    out = []
    for _ in range(25):
        obs, rew, term, trunc, info = env.step(rng.uniform(env.action_space.low, env.action_space.high))
        out.append((obs, rew, term, trunc, info["event"], *info["reward_terms"].values(),
                    env.agent_kinematics(), env.params.seeds))
    return env, out


def test_next_step_autoreset_identical_on_fused_and_engine_paths(monkeypatch):
    """``NEXT_STEP`` autoreset: every output of the fused step equals the episode engine's
    (``EpisodeBatch.start_group`` / ``restart``), step by step."""
    fused_env, fused = _next_step_run()
    assert fused_env.sim is not fused_env.sim  # the fused step's snapshots: a copy per access
    monkeypatch.setattr(RampMergeVectorEnv, "_init_buffers", lambda env: None)  # no fused step
    env, batch = _next_step_run()
    for a, b in zip(fused, batch):
        for x, y in zip(a, b):
            np.testing.assert_array_equal(x, y)
    assert len(set(env.params.seeds.tolist()) - set(fused[0][-1].tolist())) == 9  # all restarted
    assert env.sim is env.sim  # the engine's own state, no copy


def test_same_step_autoreset_mode():
    env = RampMergeVectorEnv(3, max_steps=4, autoreset_mode="same_step")
    assert env.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP is env.autoreset_mode
    env.reset(seed=0)
    for _ in range(4):
        obs, _r, term, trunc, info = env.step(np.zeros((3, 2)))
    assert (term | trunc).all() and info["_final_obs"].all()
    assert (obs[:, 34] == 0).all() and (info["final_obs"][:, 34] == 1).all()  # elapsed fraction
    with pytest.raises(ValueError, match="autoreset_mode"):
        RampMergeVectorEnv(3, autoreset_mode="disabled")


def test_num_envs_must_be_a_true_int_in_range():
    for bad in (True, 0, 10**7, 2.0):
        with pytest.raises(ValueError, match=r"num_envs: must be an int in \[1, 1000000\]"):
            RampMergeVectorEnv(bad)


def test_bad_thread_variable_names_itself(monkeypatch):
    monkeypatch.setenv("MERGEBENCH_VECTOR_THREADS", "abc")
    with pytest.raises(ValueError, match=r"MERGEBENCH_VECTOR_THREADS: must be a thread count >= 0.*'abc'"):
        RampMergeVectorEnv(2)


def test_complex_vector_actions_and_list_options_are_refused():
    env = RampMergeVectorEnv(2)
    with pytest.raises(ValueError, match="options: expected a dict"):
        env.reset(seed=0, options=[1, 2])
    env.reset(seed=0)
    with pytest.raises(ValueError, match="actions: expected real numbers, got complex values"):
        env.step(np.zeros((2, 2)) + 0.5j)


def test_compiled_entry_is_the_overload_of_the_arguments_types():
    @njit
    def first(a):
        return a[0] * 2

    ints, floats = np.array([7, 1], np.int64), np.array([2.5, 1.0])
    e_int, e_float = compiled_entry(first, (ints,)), compiled_entry(first, (floats,))
    if not hasattr(first, "overloads"):  # NUMBA_DISABLE_JIT: the function itself
        assert e_int is first and e_float is first
        return
    assert e_int is not first and e_float is not e_int
    assert len(first.signatures) == 2  # compiled on the way, one per set of types
    assert e_int(ints) == 14 and isinstance(e_int(ints), int)
    assert e_float(floats) == 5.0 and isinstance(e_float(floats), float)


def test_read_only_and_writable_actions_step_alike_across_pools():
    # the fused step's compiled entry is kept per argument types: read-only actions (another
    # numba type) and the pools sampled ahead as scenarios restart must give the same steps
    B, n = 16, 100  # 16 restarts every 5 steps: the pool of 256 is replaced after 80 steps
    envs = [RampMergeVectorEnv(B, max_steps=5) for _ in range(2)]
    outs = [[env.reset(seed=3)[0]] for env in envs]
    rng = np.random.default_rng(0)
    for k in range(n):
        act = np.stack([rng.uniform(-2.0, 1.5, B), rng.uniform(-0.5, 0.5, B)], axis=1)
        ro = act.copy()
        ro.flags.writeable = False
        for j, (env, out) in enumerate(zip(envs, outs)):
            obs, r, term, trunc, info = env.step(ro if (j == 1 and k % 3) else act)
            out += [obs, r, term, trunc, info["event"], *info["reward_terms"].values()]
    assert all(np.array_equal(a, b) for a, b in zip(*outs))
    assert envs[0].agent_kinematics().tobytes() == envs[1].agent_kinematics().tobytes()
