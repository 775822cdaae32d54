import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import merge_env  # noqa: F401  (registers the env id)
from merge_env.envs.gym_env import ENV_ID, RampMergeEnv
from merge_env.sim.simulator import simulate_case


def test_check_env_passes():
    check_env(RampMergeEnv(), skip_render_check=True)
    check_env(RampMergeEnv(meta_actions=True), skip_render_check=True)


def test_registered_id_makes_the_env():
    env = gymnasium.make(ENV_ID)
    obs, info = env.reset(seed=0)
    assert obs.shape == (35,) and "reward_terms" in info
    assert isinstance(env.unwrapped, RampMergeEnv)


def _rollout(seed, n=80):
    env = RampMergeEnv()
    obs, _ = env.reset(seed=seed)
    out, rews = [obs], []
    for k in range(n):
        obs, r, term, trunc, info = env.step(np.array([0.5 * np.sin(k / 5), 0.0], np.float32))
        out.append(obs)
        rews.append(r)
        assert r == pytest.approx(sum(info["reward_terms"].values()))
        if term or trunc:
            break
    return np.array(out), np.array(rews)


def test_seeded_bit_identical_and_seed_matters():
    a, ra = _rollout(5)
    b, rb = _rollout(5)
    c, _ = _rollout(6)
    assert np.array_equal(a, b) and np.array_equal(ra, rb)
    assert not np.array_equal(a[: len(c)], c[: len(a)])


def test_replay_target_follows_log_or_model():
    case, _ = simulate_case(1)
    h = case.host
    for target, expect_exact in (("log", True), ("model", False)):
        env = RampMergeEnv(target=target)
        env.reset(seed=0, options={"case": case})
        err = 0.0
        for k in range(case.n_frames - 1):
            _, _, term, trunc, _ = env.step(np.array([h.a[k + 1], (h.y[k + 1] - h.y[k]) / case.dt]))
            err = max(err, abs(env.sim_state.scene.x[0, 1] - case.target.x[k + 1]))
            if term or trunc:
                break
        assert (err < 1e-6) == expect_exact


def test_bad_actions_and_args():
    env = RampMergeEnv()
    env.reset(seed=0)
    with pytest.raises(ValueError, match="non-finite"):
        env.step(np.array([np.inf, 0.0]))
    with pytest.raises(ValueError, match="outside"):
        env.step(np.array([0.0, -3.0]))
    with pytest.raises(ValueError, match="target"):
        RampMergeEnv(target="ghost")
    m = RampMergeEnv(meta_actions=True)
    m.reset(seed=0)
    with pytest.raises(ValueError, match="meta-action"):
        m.step(7)


def test_scene_history_and_branch_from_env():
    env = RampMergeEnv()
    env.reset(seed=3)
    for _ in range(5):
        env.step(np.zeros(2, np.float32))
    hist, _dims = env.scene_history()
    assert hist.shape == (3, env.time.history_steps + 1, 4)
    sc = env.sim_state.scene
    T = 10
    plans = np.stack([sc.x[0, 0] + sc.v[0, 0] * 0.1 * np.arange(1, T + 1), np.full(T, sc.y[0, 0])], -1)[None]
    res = env.branch(plans, rng=0)
    assert res.target.shape == (1, T, 4)
    assert np.array_equal(env.sim_state.scene.x, sc.x)  # branching does not mutate the env


def test_complex_string_and_boolean_actions_are_refused():
    env = gymnasium.make(ENV_ID)
    env.reset(seed=0)
    for bad, kind in (([0.5 + 1j, 0.0], "complex"), (["0.5", "0"], "string"), ([True, False], "boolean")):
        with pytest.raises(ValueError, match=rf"expected real numbers, got {kind} values"):
            env.step(bad)
    env.step(np.zeros(2))  # a real action still steps
    env.close()


def test_reset_options_must_be_a_mapping():
    env = gymnasium.make(ENV_ID)
    with pytest.raises(ValueError, match=r"options: expected a dict .* got list"):
        env.reset(seed=0, options=[1, 2])
    env.reset(seed=0, options={})
    env.close()


def test_episode_frames_are_bounded_without_rendering_and_kept_with_it():
    quiet = RampMergeEnv()
    drawn = RampMergeEnv(render_mode="rgb_array")
    for env in (quiet, drawn):
        env.reset(seed=3)
        for _ in range(40):
            _, _, term, trunc, _ = env.step(np.zeros(2))
            if term or trunc:
                break
    h1 = quiet.time.history_steps + 1
    assert len(quiet.episode_frames) == h1 < len(drawn.episode_frames)
    # what the observations read is the same either way
    np.testing.assert_array_equal(quiet.scene_history()[0], drawn.scene_history()[0])
